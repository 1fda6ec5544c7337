"""Tasks: ``tau = [x_ugv(0) (4), x_uav(0) (12), x_ugv(N) (4), x_uav(N) (12)]`` (32, the paper's order).

Sampling from SPEC section 3's distribution and validation against the state boxes. Task ``i`` of
seed ``S`` is drawn from its own stream ``(S, i)``, so a set of tasks never depends on how many were
drawn together, in which order, or by how many workers.
"""

from __future__ import annotations

import numpy as np

from .config import Config, load_config

UAV_NAMES = ("x", "y", "z", "phi", "theta", "psi", "vx", "vy", "vz", "wx", "wy", "wz")
UGV_NAMES = ("x", "y", "vx", "vy")
TASK_DIM = 32
SLICES = {
    "ugv_start": slice(0, 4),
    "uav_start": slice(4, 16),
    "ugv_goal": slice(16, 20),
    "uav_goal": slice(20, 32),
}
#: columns of the x, y of both robots' start and goal, and of the UAV's start and goal altitude
TASK_XY = np.array([SLICES[k].start + i for k in SLICES for i in (0, 1)])
TASK_Z = np.array([SLICES["uav_start"].start + 2, SLICES["uav_goal"].start + 2])
ENTRY_NAMES: tuple[str, ...] = (
    tuple(f"x_ugv(0).{n}" for n in UGV_NAMES)
    + tuple(f"x_uav(0).{n}" for n in UAV_NAMES)
    + tuple(f"x_ugv(N).{n}" for n in UGV_NAMES)
    + tuple(f"x_uav(N).{n}" for n in UAV_NAMES)
)


def make_task(ugv_start, uav_start, ugv_goal, uav_goal) -> np.ndarray:
    """Assemble a ``(32,)`` task from the four states."""
    parts = [np.asarray(v, dtype=np.float64).reshape(-1) for v in (ugv_start, uav_start, ugv_goal, uav_goal)]
    for part, n, what in zip(parts, (4, 12, 4, 12), SLICES):
        if part.size != n:
            raise ValueError(f"{what} needs {n} entries, got {part.size}")
    return np.concatenate(parts)


def split_task(task: np.ndarray) -> dict[str, np.ndarray]:
    """The four states of a ``(..., 32)`` task by name."""
    task = np.asarray(task)
    return {name: task[..., s] for name, s in SLICES.items()}


def sample_task(seed: int, index: int, cfg: Config | None = None) -> np.ndarray:
    """Task ``index`` of the stream ``seed``: positions uniform in the configured ranges, rest zero."""
    cfg = cfg or load_config()
    rng = np.random.default_rng([int(seed), int(index)])
    lo, hi = cfg.tasks.xy
    zlo, zhi = cfg.tasks.uav_z
    xy = rng.uniform(lo, hi, size=(4, 2))  # ugv start, uav start, ugv goal, uav goal
    z = rng.uniform(zlo, zhi, size=2)  # uav start, uav goal
    ugv0, ugvN = np.zeros(4), np.zeros(4)
    uav0, uavN = np.zeros(12), np.zeros(12)
    ugv0[:2], uav0[:2], ugvN[:2], uavN[:2] = xy
    uav0[2], uavN[2] = z
    return make_task(ugv0, uav0, ugvN, uavN)


def sample_tasks(n: int, seed: int, cfg: Config | None = None, start: int = 0) -> np.ndarray:
    """``(n, 32)`` tasks ``start .. start+n-1`` of stream ``seed`` (SPEC section 3)."""
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    cfg = cfg or load_config()
    if n == 0:
        return np.zeros((0, TASK_DIM))
    return np.stack([sample_task(seed, start + i, cfg) for i in range(n)])


def in_distribution(tasks, cfg: Config) -> np.ndarray:
    """``(n,)`` mask: every position of the task inside the ``[tasks]`` ranges."""
    tasks = np.atleast_2d(np.asarray(tasks, dtype=np.float64))
    lo, hi = cfg.tasks.xy
    zlo, zhi = cfg.tasks.uav_z
    xy, z = tasks[:, TASK_XY], tasks[:, TASK_Z]
    return np.all((xy >= lo) & (xy <= hi), axis=1) & np.all((z >= zlo) & (z <= zhi), axis=1)


def sample_ood_tasks(n: int, seed: int, cfg: Config | None = None) -> np.ndarray:
    """``n`` out-of-distribution tasks: drawn from the wider ``[benchmark] ood_xy``/``ood_uav_z``
    ranges, keeping only those with at least one position outside the training ranges."""
    cfg = cfg or load_config()
    wide = cfg.replace(tasks={"xy": cfg.benchmark.ood_xy, "uav_z": cfg.benchmark.ood_uav_z})
    out, i = [], 0
    while len(out) < n:
        t = sample_task(seed, i, wide)
        i += 1
        if not in_distribution(t, cfg)[0]:
            out.append(t)
    return np.stack(out) if out else np.zeros((0, TASK_DIM))


def task_box(cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of every task entry (the robots' state boxes)."""
    lo = np.concatenate([cfg.ugv.state_min, cfg.uav.state_min] * 2)
    hi = np.concatenate([cfg.ugv.state_max, cfg.uav.state_max] * 2)
    return lo, hi


def validate_task(task, cfg: Config) -> np.ndarray:
    """A checked float64 ``(32,)`` copy of ``task``; a ``ValueError`` names any bad entry."""
    arr = np.asarray(task, dtype=np.float64)
    if arr.shape != (TASK_DIM,):
        raise ValueError(
            f"a task has shape ({TASK_DIM},) = [x_ugv(0) (4), x_uav(0) (12), x_ugv(N) (4), x_uav(N) (12)], got {arr.shape}"
        )
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"task[{i}] ({ENTRY_NAMES[i]}) is {arr[i]}; every entry must be finite")
    lo, hi = task_box(cfg)
    out = np.flatnonzero((arr < lo) | (arr > hi))
    if out.size:
        i = int(out[0])
        raise ValueError(
            f"task[{i}] ({ENTRY_NAMES[i]}) = {arr[i]:g} is outside its state box [{lo[i]:g}, {hi[i]:g}]"
        )
    return arr.copy()


def validate_tasks(tasks, cfg: Config) -> np.ndarray:
    """Checked ``(n, 32)`` tasks; the error names the task and the entry."""
    arr = np.asarray(tasks, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != TASK_DIM:
        raise ValueError(f"tasks have shape (n, {TASK_DIM}), got {arr.shape}")
    lo, hi = task_box(cfg)
    bad = np.flatnonzero(~(np.isfinite(arr) & (arr >= lo) & (arr <= hi)).all(axis=1))
    if bad.size:  # the first bad task, with its message
        k = int(bad[0])
        try:
            validate_task(arr[k], cfg)
        except ValueError as e:
            raise ValueError(f"tasks[{k}]: {e}") from None
    return arr.copy()
