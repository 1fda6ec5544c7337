"""Corridors: each robot's way through a scene's moving obstacles, found on a grid in space and time
(docs/formulation.md §2.1.1).

A scene's optimum is the empty world's bent around each obstacle on one side. A start made by moving a
straight line's nodes out of the obstacles (:func:`jaxho.obstacles.push_out`) passes each obstacle on
whichever side each node happens to be pushed to, and where two obstacles make a wall it leaves the path
through the wall: IPOPT then stops in a local infeasibility (``Obstacle_Slack`` after the elastic retry,
scenes 15, 39, 49, 64, 92 and 94 of seed 2028). A corridor is a path that goes around.

For one robot and one leg of the phases (start to the handover node, or the handover node to the goal)
the nodes' times are fixed by the leg's duration, so the obstacles' positions at every node are known:
a dynamic programme over the nodes on a grid of the x-y box (``corridor.grid`` m) carries the shortest
distance from the leg's first point to every cell at every node, moving at most the robot's reach
(``corridor.speed`` x its speed limit x the step) from one node to the next through cells that are free
then (every obstacle inflated by the robot's radius, ``obstacles.margin`` and ``corridor.pad``). Run
forward from both starts and backward from both goals, the four fields at the handover node give the
meeting cell of least total time, and the cells traced back from it are both robots' paths, node by node.
The legs' durations start at the obstacle-free cold start's (:meth:`jaxho.formulation.Phases.meeting`) and
are stretched by ``corridor.stretch`` where no corridor exists or the paths found are longer than the
robots cover at their ``nlp.meet_speeds`` pace.

The relaxation is jitted :mod:`jax.numpy` (a few milliseconds per scene); the trace-back is numpy.
:func:`enclosed` is the cheap proof that a scene has no plan: a start or goal walled in by standing
obstacles.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from .config import Config
from .obstacles import robot_radius
from .tasks import SLICES

#: the 8-neighbour moves of one relaxation step and their lengths in cells
_MOVES = tuple((di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1) if (di, dj) != (0, 0))
_LENGTHS = tuple(float(np.hypot(di, dj)) for di, dj in _MOVES)


@dataclass(frozen=True)
class Corridor:
    """Both robots' corridor paths node by node (``(N + 1, 2)`` x-y each, meeting at node ``N1``) and the legs'
    durations they were found for."""

    uav: np.ndarray
    ugv: np.ndarray
    durations: tuple[float, float]
    N1: int

    @property
    def dt(self) -> np.ndarray:
        """``(N,)``: the uniform steps of the two legs."""
        N, (d1, d2) = len(self.uav) - 1, self.durations
        return np.r_[np.full(self.N1, d1 / self.N1), np.full(N - self.N1, d2 / (N - self.N1))]

    @property
    def times(self) -> np.ndarray:
        """``(N + 1,)``: the node times."""
        return np.r_[0.0, np.cumsum(self.dt)]


class Grid:
    """The x-y box of both robots' states as cells of ``corridor.grid`` m (centres ``x[i], y[j]``)."""

    def __init__(self, cfg: Config):
        lo = np.maximum(cfg.uav.state_min[:2], cfg.ugv.state_min[:2])
        hi = np.minimum(cfg.uav.state_max[:2], cfg.ugv.state_max[:2])
        h = cfg.corridor.grid
        self.h = h
        self.x = np.arange(lo[0] + h / 2, hi[0], h)
        self.y = np.arange(lo[1] + h / 2, hi[1], h)
        self.shape = (len(self.x), len(self.y))

    def cell(self, p) -> tuple[int, int]:
        """The cell nearest to the point ``p`` (clipped into the grid)."""
        i = int(np.clip(np.round((p[0] - self.x[0]) / self.h), 0, self.shape[0] - 1))
        j = int(np.clip(np.round((p[1] - self.y[0]) / self.h), 0, self.shape[1] - 1))
        return i, j

    def point(self, ij) -> np.ndarray:
        return np.array([self.x[ij[0]], self.y[ij[1]]])


@lru_cache(maxsize=8)
def _relaxation(shape: tuple[int, int], h: float):
    """The jitted dynamic programme over one leg's nodes: ``(C0 (H, W), free_mid (n, H, W), free_node (n, H, W),
    pull (n, H, W), reach) -> C (n + 1, H, W)``: ``C[k]`` the least 8-neighbour path length plus the ``pull`` of each
    node's cell from where ``C0`` is finite, moving at most ``reach`` cells between nodes through cells free at
    mid-step and ending in one free at the node."""
    H, W = shape

    def relax(C, free, reach):
        def step(_, C):
            P = jnp.pad(C, 1, constant_values=jnp.inf)
            best = C
            for (di, dj), L in zip(_MOVES, _LENGTHS):
                best = jnp.minimum(best, P[1 + di:1 + di + H, 1 + dj:1 + dj + W] + h * L)
            return jnp.where(free, best, jnp.inf)

        return jax.lax.fori_loop(0, reach, step, C)

    def run(C0, free_mid, free_node, pull, reach):
        def node(C, frees):
            mid, end, cost = frees
            C = jnp.where(end, relax(C, mid, reach) + cost, jnp.inf)
            return C, C

        _, Cs = jax.lax.scan(node, C0, (free_mid, free_node, pull))
        return jnp.concatenate([C0[None], Cs])

    return jax.jit(run)


def _free(grid: Grid, obstacles: np.ndarray, times: np.ndarray, inflation: float) -> np.ndarray:
    """``(len(times), H, W)``: whether each cell is outside every obstacle (inflated) at each time."""
    X, Y = np.meshgrid(grid.x, grid.y, indexing="ij")
    free = np.ones((len(times),) + grid.shape, dtype=bool)
    for x, y, r, vx, vy in obstacles:
        cx, cy = x + vx * times, y + vy * times
        R = r + inflation
        free &= (X[None] - cx[:, None, None]) ** 2 + (Y[None] - cy[:, None, None]) ** 2 >= R * R
    return free


def _clear(p: np.ndarray, obstacles: np.ndarray, times: np.ndarray, inflation: float) -> np.ndarray:
    """``(len(times),)``: whether the point ``p`` is outside every obstacle (inflated) at each time."""
    c = obstacles[None, :, :2] + np.asarray(times)[:, None, None] * obstacles[None, :, 3:5]
    return np.all(np.hypot(*(c - p).transpose(2, 0, 1)) >= obstacles[:, 2] + inflation, axis=1)


def _field(grid: Grid, obstacles, first, t0: float, dt: float, n: int, inflation: float, pad: float,
           reach: int, target: np.ndarray | None = None, follow: float = 0.0) -> np.ndarray:
    """The shortest distances ``(n + 1, H, W)`` from ``first`` over the ``n`` nodes ``t0 + k dt`` (``dt < 0``: back
    in time from ``t0``), through cells outside every obstacle inflated by ``inflation + pad``; with ``target``
    (``(n + 1, 2)``, node by node in the same order) each node's distance from it, times ``follow``, is added."""
    t = t0 + dt * np.arange(n + 1)
    free_node = _free(grid, obstacles, t[1:], inflation + pad)
    free_mid = _free(grid, obstacles, t[:-1] + dt / 2, inflation + pad)
    C0 = np.full(grid.shape, np.inf)
    i, j = grid.cell(first)
    C0[i, j] = 0.0
    # the robot may stay at its own start or goal while that point (not its cell's centre) is clear without the pad
    here = np.asarray(first, dtype=np.float64)
    free_node[:, i, j] |= _clear(here, obstacles, t[1:], inflation)
    free_mid[:, i, j] |= _clear(here, obstacles, t[1:] - dt / 2, inflation)
    pull = np.zeros(free_node.shape)
    if target is not None and follow > 0:
        X, Y = np.meshgrid(grid.x, grid.y, indexing="ij")
        pull = follow * np.hypot(X[None] - target[1:, 0, None, None], Y[None] - target[1:, 1, None, None])
    run = _relaxation(grid.shape, grid.h)
    return np.asarray(run(C0, free_mid, free_node, pull, np.int32(reach)))


def _trace(grid: Grid, C: np.ndarray, end: tuple[int, int], reach: int) -> np.ndarray:
    """The cells ``(n + 1, 2)`` of a shortest path in the fields ``C`` ending at ``end`` on the last node: each node's
    cell the predecessor within ``reach`` of least ``C[k] + distance``, near ties broken towards an even pace."""
    n = len(C) - 1
    cells = [np.array(end)]
    offs = np.array([(a, b) for a in range(-reach, reach + 1) for b in range(-reach, reach + 1)])
    dist = grid.h * np.hypot(offs[:, 0], offs[:, 1])
    for k in range(n - 1, -1, -1):
        c = cells[-1]
        cand = c + offs
        ok = np.all((cand >= 0) & (cand < np.array(grid.shape)), axis=1)
        cand, d = cand[ok], dist[ok]
        val = C[k][cand[:, 0], cand[:, 1]]
        total = val + d
        best = np.min(total)
        here = C[k + 1][c[0], c[1]]
        target = here * k / (k + 1)  # an even pace: k / (k + 1) of the way at node k
        near = np.flatnonzero(total <= best + 0.5 * grid.h)
        pick = near[np.argmin(np.abs(val[near] - target))]
        cells.append(cand[pick])
    return np.array(cells[::-1])


def speed_limit(cfg: Config, robot: str) -> float:
    """The robot's horizontal speed limit (m/s): the least of its velocity box's x-y bounds."""
    params, at = (cfg.uav, 6) if robot == "uav" else (cfg.ugv, 2)
    return float(min(min(-lo, hi) for lo, hi in zip(params.state_min[at:at + 2], params.state_max[at:at + 2])))


def _reach(cfg: Config, robot: str, dt: float, h: float) -> int:
    """Cells a robot may move between two nodes ``dt`` apart: ``corridor.speed`` of its speed limit."""
    return max(1, int(cfg.corridor.speed * speed_limit(cfg, robot) * dt / h))


def find(task: np.ndarray, obstacles: np.ndarray, cfg: Config, meeting: np.ndarray, t1: float, t2: float,
         N1: int, N: int, follow: dict[str, np.ndarray] | None = None) -> Corridor | None:
    """Both robots' corridors for legs of ``t1`` and ``t2`` seconds meeting at node ``N1`` of ``N``, or ``None``
    where no cell can be met in time by both (see the module's docstring). ``meeting`` (the obstacle-free start's)
    breaks ties. ``follow`` (robot -> ``(N + 1, 2)`` x-y node by node, a prediction): each node's distance from it
    counts ``corridor.follow`` times as much as the path's length, so that the corridor keeps to it where it is free."""
    grid = Grid(cfg)
    nlp = cfg.nlp
    pad = cfg.corridor.pad
    points = {r: (task[SLICES[f"{r}_start"]][:2], task[SLICES[f"{r}_goal"]][:2]) for r in ("uav", "ugv")}
    n1, n2 = N1, N - N1
    fields, reach = {}, {}
    for r, (a, b) in points.items():
        infl = robot_radius(cfg, r) + cfg.obstacles.margin
        reach[r] = (_reach(cfg, r, t1 / n1, grid.h), _reach(cfg, r, t2 / n2, grid.h))
        tg = None if follow is None else np.asarray(follow[r], dtype=np.float64)
        lam = cfg.corridor.follow
        fields[r] = (_field(grid, obstacles, a, 0.0, t1 / n1, n1, infl, pad, reach[r][0],
                            None if tg is None else tg[:N1 + 1], lam),
                     _field(grid, obstacles, b, t1 + t2, -t2 / n2, n2, infl, pad, reach[r][1],
                            None if tg is None else tg[N1:][::-1], lam))
    vA, vG = nlp.meet_speeds
    J = ((fields["uav"][0][-1] + fields["uav"][1][-1]) / vA + (fields["ugv"][0][-1] + fields["ugv"][1][-1]) / vG)
    if not np.isfinite(J).any():
        return None
    X, Y = np.meshgrid(grid.x, grid.y, indexing="ij")
    J = J + 1e-6 * np.hypot(X - meeting[0], Y - meeting[1])  # ties: towards the obstacle-free meeting point
    m = np.unravel_index(int(np.argmin(J)), J.shape)
    paths = {}
    for r in ("uav", "ugv"):
        f1, f2 = fields[r]
        first = _trace(grid, f1, m, reach[r][0])
        second = _trace(grid, f2, m, reach[r][1])[::-1]  # traced back in time from the goal
        cells = np.concatenate([first, second[1:]])
        p = np.stack([grid.x[cells[:, 0]], grid.y[cells[:, 1]]], axis=1)
        p[0], p[-1] = points[r]  # the task's own start and goal, not their cells
        paths[r] = p
    return Corridor(paths["uav"], paths["ugv"], (float(t1), float(t2)), N1)


def corridor(task: np.ndarray, obstacles: np.ndarray, cfg: Config, meeting: np.ndarray, t1: float, t2: float,
             N1: int, N: int, follow: dict[str, np.ndarray] | None = None) -> Corridor | None:
    """:func:`find` for the obstacle-free start's legs, stretched by ``corridor.stretch`` until a corridor exists
    and the robots cover its paths at their ``nlp.meet_speeds`` pace; ``None`` if none is found within the longest
    legs the steps allow (``nlp.dt_max``)."""
    nlp = cfg.nlp
    n1, n2 = N1, N - N1
    top1, top2 = n1 * nlp.dt_max, n2 * nlp.dt_max
    found = None
    for _ in range(cfg.corridor.tries):
        c = find(task, obstacles, cfg, meeting, t1, t2, N1, N, follow)
        if c is not None:
            found = c
            # the legs each robot needs at its pace along the corridor found (the UGV's the slower)
            need = _needed(c, cfg, N1)
            if need[0] <= t1 * 1.05 and need[1] <= t2 * 1.05:
                return c
            t1n, t2n = min(max(t1, need[0]), top1), min(max(t2, need[1]), top2)
        else:
            t1n, t2n = min(t1 * cfg.corridor.stretch, top1), min(t2 * cfg.corridor.stretch, top2)
        if (t1n, t2n) == (t1, t2):
            break
        t1, t2 = t1n, t2n
    return found


def cold_corridor(task: np.ndarray, obstacles: np.ndarray, cfg: Config) -> Corridor | None:
    """The corridors of a scene's cold start: :func:`corridor` for the obstacle-free cold start's meeting point and legs
    (:meth:`jaxho.formulation.Phases.meeting`); ``None`` where none is found or the formulation has no two legs."""
    from .formulation import formulation

    form = formulation(cfg)
    if form.legs is None:
        return None
    m, t1, t2 = form.meeting(task)
    return corridor(task, np.asarray(obstacles, dtype=np.float64).reshape(-1, 5), cfg, m, t1, t2, *form.legs)


def _needed(c: Corridor, cfg: Config, N1: int) -> tuple[float, float]:
    vA, vG = (cfg.corridor.pace * v for v in cfg.nlp.meet_speeds)
    out = []
    for sl in (slice(0, N1 + 1), slice(N1, None)):
        la = float(np.sum(np.linalg.norm(np.diff(c.uav[sl], axis=0), axis=1)))
        lg = float(np.sum(np.linalg.norm(np.diff(c.ugv[sl], axis=0), axis=1)))
        out.append(max(la / vA, lg / vG))
    return out[0], out[1]


def is_clear(x_uav: np.ndarray, x_ugv: np.ndarray, dt: np.ndarray, obstacles: np.ndarray, cfg: Config) -> bool:
    """Whether both robots' nodes, and the midpoints between them, are outside every obstacle inflated by the robot's
    radius and ``obstacles.margin`` at their times."""
    t = np.r_[0.0, np.cumsum(dt)]
    for robot, x in (("uav", x_uav), ("ugv", x_ugv)):
        p = np.concatenate([x[:, :2], (x[1:, :2] + x[:-1, :2]) / 2])
        tt = np.concatenate([t, (t[1:] + t[:-1]) / 2])
        c = obstacles[None, :, :2] + tt[:, None, None] * obstacles[None, :, 3:5]
        R = obstacles[:, 2] + robot_radius(cfg, robot) + cfg.obstacles.margin
        if np.any(np.hypot(*(c - p[:, None]).transpose(2, 0, 1)) < R):
            return False
    return True


def bend(task: np.ndarray, obstacles: np.ndarray, cfg: Config, x_uav: np.ndarray, x_ugv: np.ndarray, dt: np.ndarray,
         N1: int, N: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """A predicted start ``(x_uav, x_ugv, dt)`` that passes through an obstacle, moved into the corridor nearest to it:
    :func:`corridor` for its own legs' durations, each node pulled towards the prediction's (``corridor.follow``).
    A node whose corridor cell is the prediction's own keeps the prediction's position and velocity; the others take
    the corridor's position and the velocity its central differences give. ``None`` where the prediction is clear
    (:func:`is_clear`) or no corridor is found: the start is then the prediction."""
    obstacles = np.asarray(obstacles, dtype=np.float64).reshape(-1, 5)
    if not len(obstacles) or is_clear(x_uav, x_ugv, dt, obstacles, cfg):
        return None
    t1, t2 = float(np.sum(dt[:N1])), float(np.sum(dt[N1:]))
    follow = {"uav": x_uav[:, :2], "ugv": x_ugv[:, :2]}
    way = corridor(task, obstacles, cfg, x_ugv[N1, :2], t1, t2, N1, N, follow)
    if way is None:
        return None
    grid = Grid(cfg)
    new_dt, t = way.dt, way.times
    out = []
    for robot, x, vel in (("uav", x_uav, slice(6, 8)), ("ugv", x_ugv, slice(2, 4))):
        x = np.array(x, dtype=np.float64, copy=True)
        path = getattr(way, robot)
        moved = np.array([grid.cell(path[k]) != grid.cell(x[k, :2]) for k in range(N + 1)])
        moved[0] = moved[-1] = False
        if moved.any():
            x[moved, :2] = path[moved]
            v = np.gradient(x[:, :2], t, axis=0)
            x[moved, vel] = v[moved]
        out.append(x)
    return out[0], out[1], new_dt


def winding(path: np.ndarray, t: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
    """``(m,)``: the angle (in units of pi) a path ``(K, 2)`` at times ``t`` sweeps about each obstacle's moving centre,
    positive counter-clockwise: the side it passes on (near +-1 where it goes half around, near 0 for one far away)."""
    c = obstacles[None, :, :2] + np.asarray(t)[:, None, None] * obstacles[None, :, 3:5]
    q = np.asarray(path)[:, None, :2] - c  # (K, m, 2)
    a, b = q[:-1], q[1:]
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return np.sum(np.arctan2(cross, np.sum(a * b, axis=-1)), axis=0) / np.pi


def windings(task: np.ndarray, obstacles: np.ndarray, cfg: Config) -> np.ndarray:
    """``(m, 2)``: the winding (:func:`winding`) of the UAV's and the UGV's cold-start corridor about each obstacle:
    the sides a scenes model is told (``[surrogate] obstacle_sides``); zeros where no corridor is found."""
    obstacles = np.asarray(obstacles, dtype=np.float64).reshape(-1, 5)
    out = np.zeros((len(obstacles), 2))
    way = cold_corridor(task, obstacles, cfg) if len(obstacles) else None
    if way is None:
        return out
    out[:, 0] = winding(way.uav, way.times, obstacles)
    out[:, 1] = winding(way.ugv, way.times, obstacles)
    return out


def enclosed(task: np.ndarray, obstacles: np.ndarray, cfg: Config) -> str | None:
    """Why a scene has no plan, if standing obstacles wall a robot's start off from its goal, or the UGV's start off
    from every place the UAV can reach; ``None`` otherwise (which proves nothing: moving obstacles are left out).

    A cell is walled only if it lies wholly inside an obstacle inflated by the robot's radius and ``obstacles.margin``
    (the NLP's rows), so every continuous path keeps to the other cells, and two points in different 8-connected
    components of those cannot be joined: a proof, up to the obstacles' motion."""
    obstacles = np.asarray(obstacles, dtype=np.float64).reshape(-1, 5)
    standing = obstacles[(obstacles[:, 3] == 0) & (obstacles[:, 4] == 0)]
    if not len(standing):
        return None
    grid = Grid(cfg)
    X, Y = np.meshgrid(grid.x, grid.y, indexing="ij")
    half = grid.h / np.sqrt(2.0)
    reach = {}
    for robot in ("uav", "ugv"):
        open_ = np.ones(grid.shape, dtype=bool)
        for x, y, r, _, _ in standing:
            open_ &= np.hypot(X - x, Y - y) + half >= r + robot_radius(cfg, robot) + cfg.obstacles.margin
        start = grid.cell(task[SLICES[f"{robot}_start"]][:2])
        goal = grid.cell(task[SLICES[f"{robot}_goal"]][:2])
        seen = _component(open_, start)
        if not seen[goal]:
            return f"standing obstacles wall the {robot.upper()}'s start off from its goal"
        reach[robot] = seen
    if not np.any(reach["uav"] & reach["ugv"]):
        return "standing obstacles wall the UGV off from every place the UAV can reach: no handover"
    return None


def _component(open_: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """The 8-connected component of the open cells holding ``start`` (empty if ``start`` is walled)."""
    from scipy import ndimage

    labels, _ = ndimage.label(open_, structure=np.ones((3, 3), dtype=bool))
    return labels == labels[start] if labels[start] else np.zeros_like(open_)
