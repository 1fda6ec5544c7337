"""Tasks: ``tau = [x_ugv(0) (4), x_uav(0) (12), x_ugv(N) (4), x_uav(N) (12)]`` (32, the paper's order).

Sampling from the distribution of docs/formulation.md §3 and validation against the state boxes. Task ``i`` of
seed ``S`` is drawn from its own stream ``(S, i)``, so a set of tasks never depends on how many were
drawn together, in which order, or by how many workers.
"""

from __future__ import annotations

import numpy as np

from .config import Config, load_config
from .errors import TaskError
from .states import HORIZONTAL, STATE_DIMS, STATE_NAMES, TASK_DIM, TASK_PARTS, UAV_DIM, UAV_Z, UGV_DIM

_DIMS = [STATE_DIMS[robot] for _, robot in TASK_PARTS]
_OFFSETS = np.cumsum([0, *_DIMS]).tolist()
#: the task's four states by name, in the order of :data:`~jaxho.states.TASK_PARTS`
SLICES = {name: slice(a, a + n) for (name, _), a, n in zip(TASK_PARTS, _OFFSETS, _DIMS)}
#: columns of the x, y of both robots' start and goal, and of the UAV's start and goal altitude
TASK_XY = np.array([SLICES[k].start + i for k in SLICES for i in range(HORIZONTAL.start, HORIZONTAL.stop)])
TASK_Z = np.array([SLICES["uav_start"].start + UAV_Z, SLICES["uav_goal"].start + UAV_Z])


def _symbol(part: str) -> str:
    """A task part's state as the docs write it: ``"uav_goal" -> "x_uav(N)"``."""
    robot, end = part.split("_")
    return f"x_{robot}({'0' if end == 'start' else 'N'})"


ENTRY_NAMES: tuple[str, ...] = tuple(f"{_symbol(name)}.{n}" for name, robot in TASK_PARTS for n in STATE_NAMES[robot])
#: ``[x_ugv(0) (4), x_uav(0) (12), x_ugv(N) (4), x_uav(N) (12)]``, for error messages
_LAYOUT = "[" + ", ".join(f"{_symbol(name)} ({STATE_DIMS[robot]})" for name, robot in TASK_PARTS) + "]"


def make_task(ugv_start, uav_start, ugv_goal, uav_goal) -> np.ndarray:
    """Assemble a ``(32,)`` task from the four states."""
    parts = [np.asarray(v, dtype=np.float64).reshape(-1) for v in (ugv_start, uav_start, ugv_goal, uav_goal)]
    for part, (what, s) in zip(parts, SLICES.items()):
        n = s.stop - s.start
        if part.size != n:
            raise TaskError(f"{what} needs {n} entries, got {part.size}")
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
    ugv0, ugvN = np.zeros(UGV_DIM), np.zeros(UGV_DIM)
    uav0, uavN = np.zeros(UAV_DIM), np.zeros(UAV_DIM)
    ugv0[HORIZONTAL], uav0[HORIZONTAL], ugvN[HORIZONTAL], uavN[HORIZONTAL] = xy
    uav0[UAV_Z], uavN[UAV_Z] = z
    return make_task(ugv0, uav0, ugvN, uavN)


def sample_tasks(n: int, seed: int, cfg: Config | None = None, start: int = 0) -> np.ndarray:
    """``(n, 32)`` tasks ``start .. start+n-1`` of stream ``seed`` (docs/formulation.md §3)."""
    if n < 0:
        raise TaskError(f"n must be >= 0, got {n}")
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


def as_numbers(x, what: str, error: type[Exception] = TaskError) -> np.ndarray:
    """``x`` as a float64 array; ``error`` naming ``what`` and the first entry that is no real number (a string,
    ``None``, a boolean, a complex number, a nested table), or the ragged nesting. Finiteness is the caller's."""
    if isinstance(x, (str, bytes, dict)) or x is None:
        raise error(f"{what} must be an array of numbers, got {type(x).__name__} {str(x)[:40]!r}")
    try:
        arr = np.asarray(x)
    except (ValueError, TypeError) as e:  # ragged nesting
        raise error(f"{what} is not a regular array of numbers ({str(e).splitlines()[0][:120]})") from None
    if arr.dtype.kind in "iuf":
        return arr.astype(np.float64)
    flat = arr.reshape(-1)
    for i, v in enumerate(flat):
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
            where = f"entry {np.unravel_index(i, arr.shape) if arr.ndim > 1 else i}" if arr.ndim else "its value"
            raise error(f"{what}: {where} is {v!r} ({type(v).__name__}), not a real number")
    try:
        return arr.astype(np.float64)
    except OverflowError:  # an integer too large for a float
        raise error(f"{what} holds an integer too large for a float") from None


def validate_task(task, cfg: Config) -> np.ndarray:
    """A checked float64 ``(32,)`` copy of ``task``; a :class:`~jaxho.errors.TaskError` (a ``ValueError``) names any bad entry."""
    arr = as_numbers(task, "a task")
    if arr.shape != (TASK_DIM,):
        raise TaskError(
            f"a task has shape ({TASK_DIM},) = {_LAYOUT}, got {arr.shape}"
        )
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        i = int(bad[0])
        raise TaskError(f"task[{i}] ({ENTRY_NAMES[i]}) is {arr[i]}; every entry must be finite")
    lo, hi = task_box(cfg)
    out = np.flatnonzero((arr < lo) | (arr > hi))
    if out.size:
        i = int(out[0])
        raise TaskError(
            f"task[{i}] ({ENTRY_NAMES[i]}) = {arr[i]:g} is outside its state box [{lo[i]:g}, {hi[i]:g}]"
        )
    return arr.copy()


def validate_tasks(tasks, cfg: Config) -> np.ndarray:
    """Checked ``(n, 32)`` tasks; the error names the task and the entry."""
    arr = as_numbers(tasks, "tasks")
    if arr.ndim != 2 or arr.shape[1] != TASK_DIM:
        raise TaskError(f"tasks have shape (n, {TASK_DIM}), got {arr.shape}")
    lo, hi = task_box(cfg)
    bad = np.flatnonzero(~(np.isfinite(arr) & (arr >= lo) & (arr <= hi)).all(axis=1))
    if bad.size:  # the first bad task, with its message
        k = int(bad[0])
        try:
            validate_task(arr[k], cfg)
        except TaskError as e:
            raise TaskError(f"tasks[{k}]: {e}") from None
    return arr.copy()
